from setuptools import find_packages, setup

package_name = 'cndsc_tools'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'pyyaml'],
    zip_safe=True,
    maintainer='cndsc developers',
    maintainer_email='cndsc@example.org',
    description='Experiments on the cndsc node graph: spec checks, presets, process supervision',
    license='Apache-2.0',
)
