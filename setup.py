"""ament_python package fpm_guard (also installable with pip)."""

from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'fpm_guard'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages',
         ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/geometry',
         glob('config/geometry/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'PyYAML'],
    # colcon runs pytest only when the package declares it for its tests
    extras_require={'test': ['pytest']},
    tests_require=['pytest'],
    zip_safe=True,
    maintainer='fpm_guard developers',
    maintainer_email='fpm-guard@example.com',
    description='Singularity guard for Gough-Stewart platforms.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'guard = fpm_guard.ros.start:main',
            'fpm-guard = fpm_guard.cli:main',
        ],
    },
)
