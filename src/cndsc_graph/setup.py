
from setuptools import find_packages, setup

package_name = 'cndsc_graph'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cndsc developers',
    maintainer_email='cndsc@example.org',
    description='Shared pieces of the cndsc node graph',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder_node = cndsc_graph.recorder_node:main',
        ],
    },
)
