from setuptools import find_packages, setup

package_name = 'rwbike_bag'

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
    description='MCAP bags in the rosbag2 layout for rwbike: write, read, recover, record, play, analyse.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'record = rwbike_bag.record_node:main',
            'play = rwbike_bag.play_node:main',
        ],
    },
)
