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
    description=('Tuning: the particle-swarm optimiser, tuning sessions (log, resume, check) and '
                 'the evaluators.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)
