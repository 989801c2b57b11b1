"""
Per-stamp status codes; the numbers are those of ``pose_interp_interfaces/srv/GetPose``.
"""

from __future__ import annotations

OK = 0
EXTRAPOLATED = 1
OUT_OF_RANGE = 2
IN_GAP = 3
NO_DATA = 4

STATUS_NAMES = {
    OK: 'OK',
    EXTRAPOLATED: 'EXTRAPOLATED',
    OUT_OF_RANGE: 'OUT_OF_RANGE',
    IN_GAP: 'IN_GAP',
    NO_DATA: 'NO_DATA',
}


def status_name(code: int) -> str:
    """
    Name of a status code.

    Parameters
    ----------
    code : int
        One of the module's constants.

    Returns
    -------
    str
        Its name, or ``'UNKNOWN(<code>)'``.
    """
    return STATUS_NAMES.get(int(code), f'UNKNOWN({int(code)})')
