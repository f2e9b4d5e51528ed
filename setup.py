from glob import glob

from setuptools import find_packages, setup

package_name = 'flower_seg_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={
        package_name: ['models/*.pt', 'data/samples/*', 'annotation/static/*'],
    },
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='flower_seg_ros maintainers',
    maintainer_email='maintainers@flower-seg-ros.invalid',
    description='Fruit-tree flower segmentation (CNN + RGR) and bloom counting for ROS 2.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'flower-seg = flower_seg_ros.cli:main',
            # node_process: SIGINT handled before the node modules' imports
            'segmenter = flower_seg_ros.node_process:segmenter',
            'image_player = flower_seg_ros.node_process:image_player',
            'bloom_mapper = flower_seg_ros.node_process:bloom_mapper',
        ],
    },
)
