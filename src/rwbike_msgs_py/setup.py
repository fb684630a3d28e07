
from setuptools import find_packages, setup

package_name = 'rwbike_msgs_py'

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
    description='The rwbike interface contract: topic names, QoS, frames, message conversions, and the node helpers (entry, parameters, shutdown, times, argument types).',
    license='Apache-2.0',
)
