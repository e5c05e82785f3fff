from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'belt_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        # config/ is a link to the workspace's top-level config/ (one copy of every YAML).
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description='Launch files, configs and the demo of beltdrive.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'belt_demo = belt_core.entry:belt_demo',
            'belt_excite = belt_core.entry:belt_excite',
        ],
    },
)
