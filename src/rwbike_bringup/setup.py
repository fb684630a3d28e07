import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'rwbike_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'sweeps'), glob('sweeps/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'hook'), glob('hook/*.dsv')),
        (os.path.join('share', package_name, 'layouts'),
         glob('layouts/*.json') + glob('layouts/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rwbike maintainers',
    maintainer_email='maintainers@rwbike.org',
    description='The rwbike command, parameter files and launch file for the rwbike workspace.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rwbike = rwbike_bringup.cli:main',
        ],
    },
)
