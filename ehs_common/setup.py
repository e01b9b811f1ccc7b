from setuptools import find_packages, setup

package_name = 'ehs_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_common']),
        ('share/ehs_common', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('Shared layer: Table 1 and the other parameter records, topic names, the '
                 'reduced model, typed episode outcomes, metrics, scheduling and the ROS shell '
                 'helpers. Imports no other ehs package.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
