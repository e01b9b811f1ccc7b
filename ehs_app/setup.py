from setuptools import find_packages, setup

package_name = 'ehs_app'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_app']),
        ('share/ehs_app', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('The application: the ehs CLI (cli/ package of thin commands), report, '
                 'reproduce, replay, re-estimation, the fault drills and the Foxglove live view.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ehs = ehs_app.cli:main',
        ],
    },
)
