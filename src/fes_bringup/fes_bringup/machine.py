"""The machine and the software versions a measurement was made on (benchmarks, studies)."""

from importlib import metadata
import os
from pathlib import Path
import platform

from fes_common.realtime import cpuidle_driver

VERSIONED = ('casadi', 'numpy', 'scipy', 'rclpy', 'mcap', 'rosbags', 'pyserial', 'dask',
             'distributed')


def machine_info() -> dict:
    """Describe the machine and software the numbers were measured on."""
    cpu = platform.processor() or ''
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    versions = {'python': platform.python_version()}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        'hostname': platform.node(),
        'cpu': cpu,
        'cpu_count': os.cpu_count(),
        # Whether idle CPUs can be kept polling while the loop runs (None: they halt, the
        # loop's wake-ups are slower; fes_common.realtime.low_latency_idle).
        'cpuidle_driver': cpuidle_driver(),
        'platform': platform.platform(),
        'versions': versions,
    }
