from setuptools import find_packages, setup

package_name = 'ehs_observer'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_observer']),
        ('share/ehs_observer', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description='State source for the controller: measured states (and the Kalman observer).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'observer = ehs_observer.observer_node:main',
        ],
    },
)
