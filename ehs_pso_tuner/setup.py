from setuptools import find_packages, setup

package_name = 'ehs_pso_tuner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_pso_tuner']),
        ('share/ehs_pso_tuner', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description='Episode runner, bag recorder, metrics and (later) the PSO tuner.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = ehs_pso_tuner.recorder_node:main',
            'composed_graph = ehs_pso_tuner.composed:main',
            'loop_graph = ehs_pso_tuner.composed:loop_main',
            'sim_loop = ehs_pso_tuner.composed:sim_loop_main',
            'bridge_loop = ehs_pso_tuner.composed:bridge_loop_main',
            'ehs = ehs_pso_tuner.cli:main',
        ],
    },
)
