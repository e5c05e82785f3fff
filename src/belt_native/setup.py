import hashlib
import os

from setuptools import Extension
from setuptools import find_packages
from setuptools import setup

package_name = 'belt_native'
here = os.path.dirname(os.path.abspath(__file__))
source = os.path.join('belt_native', '_kernels.c')
with open(os.path.join(here, source), 'rb') as fh:
    source_sha = hashlib.sha256(fh.read()).hexdigest()

# optional=True: a machine without a C compiler or Python headers installs the package without
# the extension; belt_core then says so and runs its reference path.
# -ffp-contract=off: no fused multiply-adds, so the plant's RK4 step rounds exactly like the
# Python reference (belt_core.integrators), operation for operation.
# BELT_KERNELS_SHA256: the source's hash, compiled in, so that belt_native can tell a build that
# is older than its source (an editable install does not rebuild by itself).
# libdl: MpcKernel.attach finds DAQP's C functions in the loaded daqp module (dlopen, dlsym).
kernels = Extension('belt_native._kernels', sources=[source],
                    extra_compile_args=['-O2', '-ffp-contract=off', '-std=c99'],
                    define_macros=[('BELT_KERNELS_SHA256', f'"{source_sha}"')],
                    libraries=['m', 'dl'], optional=True)

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    ext_modules=[kernels],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description='Compiled MPC and plant kernels for belt_core (optional C extension).',
    license='Apache-2.0',
)
