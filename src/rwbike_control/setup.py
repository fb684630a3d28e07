
from setuptools import find_packages, setup

package_name = 'rwbike_control'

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
    description='LQR, linear MPC and nonlinear MPC strategies, supervisor, criteria and the controller node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'controller = rwbike_control.controller_node:main',
        ],
    },
)
