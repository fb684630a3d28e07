
from setuptools import find_packages, setup

package_name = 'rwbike_plant'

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
    maintainer='rwbike maintainers',
    maintainer_email='maintainers@rwbike.org',
    description='Physical model of the reaction-wheel bicycle robot, sensor models and the simulated plant node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim = rwbike_plant.sim_node:main',
            'driver = rwbike_plant.driver_node:main',
            'fake_mcu = rwbike_plant.fake_mcu:main',
        ],
    },
)
