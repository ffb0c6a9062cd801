from setuptools import find_packages, setup

package_name = 'cndsc_runtime'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml', 'fastdds_udp_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cndsc developers',
    maintainer_email='cndsc@example.org',
    description='What every cndsc node shares: conversion, node support, the recorder',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder_node = cndsc_runtime.recorder_node:main',
            'feeder_node = cndsc_runtime.feeder_node:main',
            'replay = cndsc_runtime.replay:main',
            'cndsc_container = cndsc_runtime.container:main',
        ],
    },
)
