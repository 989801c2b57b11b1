"""
Print the exact pins of the distributions that pip installed into the running interpreter.

Used by ``make constraints``. The ROS wheels and the rosidl builds also leave egg-info folders of
ROS packages (``rclpy``, ``geometry_msgs``, the project's interfaces) that no index serves; pip did
not install those (no ``INSTALLER`` file), so they are left out, as are pip itself and the
project's own editable install.
"""

from __future__ import annotations

import importlib.metadata as metadata
import sys

EXCLUDED = {'pip', 'pose-interp', 'pose_interp'}


def main() -> int:
    pins = {}
    for dist in metadata.distributions():
        name = dist.metadata['Name']
        if not name or name.lower() in EXCLUDED:
            continue
        if (dist.read_text('INSTALLER') or '').strip() != 'pip':
            continue
        if dist.read_text('direct_url.json'):
            continue
        pins[name.lower()] = f'{name}=={dist.version}'
    for key in sorted(pins):
        print(pins[key])
    return 0


if __name__ == '__main__':
    sys.exit(main())
