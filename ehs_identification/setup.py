from setuptools import find_packages, setup

package_name = 'ehs_identification'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/ehs_identification']),
        ('share/ehs_identification', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='EHS maintainers',
    maintainer_email='ehs@example.org',
    description=('System identification: the plant parameters from recorded episodes, with '
                 'confidence intervals; predictions of unseen episodes.'),
    license='Apache-2.0',
)
