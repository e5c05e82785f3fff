from setuptools import find_packages
from setuptools import setup

package_name = 'belt_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description=('The one-process arrangements of beltdrive: belt_control (joint and '
                 'controllers in one real-time loop), belt_composed (the nodes on one executor).'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'belt_control = belt_core.entry:belt_control',
            'belt_composed = belt_core.entry:belt_composed',
        ],
    },
)
