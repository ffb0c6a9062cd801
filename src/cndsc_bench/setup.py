from setuptools import find_packages, setup

package_name = 'cndsc_bench'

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
    maintainer='cndsc developers',
    maintainer_email='cndsc@example.org',
    description='Benchmarks of the cndsc graph: ping-pong, skeleton graph, real time under load',
    license='Apache-2.0',
)
