from setuptools import find_packages, setup

package_name = 'ehs_rig'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_rig']),
        ('share/ehs_rig', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('Rig layer: the safety supervisor, the rig driver interface, the UDP protocol, the rig node base and the hardware bridge node.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rig_bridge = ehs_rig.bridge_node:main',
        ],
    },
)
