from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'belt_excitation_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description=('The designed identification input (belt_excitation) as a guarded command '
                 'source.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'belt_excitation = belt_core.entry:belt_excitation',
        ],
    },
)
