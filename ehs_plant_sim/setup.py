from setuptools import find_packages, setup

package_name = 'ehs_plant_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_plant_sim']),
        ('share/ehs_plant_sim', ['package.xml']),
        ('share/ehs_plant_sim/config', ['config/ehs_params.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('The simulated electro-hydraulic force rig: the nonlinear plant (eqs 1-5, '
                 'Table 1), its ROS node and a simulated I/O box on the rig UDP protocol.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant_sim = ehs_plant_sim.plant_node:main',
            'sim_device = ehs_plant_sim.device_main:main',
        ],
    },
)
