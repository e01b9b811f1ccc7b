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
    description=('Simulated electro-hydraulic force rig (eqs 1-5, Table 1), the hardware '
                 'bridge and its safety supervisor, and the shared physical parameters.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant_sim = ehs_plant_sim.plant_node:main',
            'rig_bridge = ehs_plant_sim.bridge_node:main',
            'sim_device = ehs_plant_sim.sim_device:main',
        ],
    },
)
