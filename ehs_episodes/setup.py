from setuptools import find_packages, setup

package_name = 'ehs_episodes'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_episodes']),
        ('share/ehs_episodes', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('Episodes in the graph or the twin: the graph bring-up and episode runner, the recorder, bag I/O, the twin, parameter files.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = ehs_episodes.recorder_node:main',
            'composed_graph = ehs_episodes.composed:main',
            'loop_graph = ehs_episodes.composed:loop_main',
            'sim_loop = ehs_episodes.composed:sim_loop_main',
            'bridge_loop = ehs_episodes.composed:bridge_loop_main',
            'sim_fused = ehs_episodes.composed:sim_fused_main',
            'bridge_fused = ehs_episodes.composed:bridge_fused_main',
            'sim_compiled = ehs_episodes.compiled:sim_compiled_main',
            'bridge_compiled = ehs_episodes.compiled:bridge_compiled_main',
        ],
    },
)
