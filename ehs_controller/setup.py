from setuptools import find_packages, setup

package_name = 'ehs_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_controller']),
        ('share/ehs_controller', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description='Backstepping force controller (eq 12) with its reference generator.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = ehs_controller.controller_node:main',
        ],
    },
)
