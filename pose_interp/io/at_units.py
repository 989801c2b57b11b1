"""
``--at`` stamp files in a chosen unit, and the ``auto`` rule that catches the wrong one.

``auto``: a token with a decimal point or an exponent is seconds, a bare integer nanoseconds (as
:func:`pose_interp.io.stamps.read_stamps_file` reads them). Integer seconds or milliseconds read
as nanoseconds land decades away from any recording and serve nothing, without a word; so when
no integer stamp read as nanoseconds falls near the input's time range while another unit puts
most of them inside it, the file is refused with a hint naming that unit.
"""

from __future__ import annotations

from decimal import ROUND_HALF_EVEN, Decimal
import os
import re

import numpy as np

from pose_interp.io.errors import InputFileError
from pose_interp.io.stamps import INT64_MAX, INT64_MIN, NS_PER_S, read_stamps_file

AT_UNITS = ('auto', 's', 'ms', 'us', 'ns')
NS_PER_UNIT = {'s': NS_PER_S, 'ms': 1_000_000, 'us': 1_000, 'ns': 1}
# "Near the input": within its own length (at least this many seconds) of either end.
MIN_MARGIN_S = 1.0
# A unit fits when at least this share of the integer stamps falls inside the input's range.
FIT_SHARE = 0.5
# Plain ASCII decimals (Decimal() alone would also take '1_0', 'nan', 'Infinity').
_NUMBER_RE = re.compile(r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?')


def _first_tokens(path) -> list[tuple[int, str]]:
    """(line number, first token) of the lines that are neither blank nor ``#`` comments."""
    try:
        with open(path, encoding='utf-8') as handle:
            lines = handle.read().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f'{path}: cannot read stamps: {err}') from err
    found = []
    for number, line in enumerate(lines, start=1):
        parts = line.split(None, 1)
        if parts and not parts[0].startswith('#'):
            found.append((number, parts[0].rstrip(',')))
    if not found:
        raise InputFileError(f'{path}: no stamps in the file')
    return found


def _is_integer(token: str) -> bool:
    body = token[1:] if token[:1] in '+-' else token
    return body.isascii() and body.isdigit()


def _in_unit(path, unit: str) -> np.ndarray:
    scale = Decimal(NS_PER_UNIT[unit])
    values = []
    for number, token in _first_tokens(path):
        if _NUMBER_RE.fullmatch(token) is None:
            raise InputFileError(f'{path}:{number}: not a number of {unit}: {token!r}')
        ns = int((Decimal(token) * scale).to_integral_value(rounding=ROUND_HALF_EVEN))
        if not INT64_MIN <= ns <= INT64_MAX:
            raise InputFileError(f'{path}:{number}: {token!r} {unit} is outside the int64 '
                                 f'nanosecond range')
        values.append(ns)
    return np.array(values, dtype=np.int64)


def read_at_file(path: str | os.PathLike[str], unit: str = 'auto',
                 span_ns: np.ndarray | None = None) -> np.ndarray:
    """
    Stamps of an ``--at`` file as int64 nanoseconds, in file order.

    Parameters
    ----------
    path : path-like
    unit : {'auto', 's', 'ms', 'us', 'ns'}
        Every token in this unit (decimals allowed), or ``auto`` (module docstring).
    span_ns : numpy.ndarray of int64, optional
        Stamps of the input (only its first and last are used) for the ``auto`` check.

    Raises
    ------
    InputFileError
        A token that is not a number in the unit (named by line), or, under ``auto``, integer
        stamps that fit the input only in another unit (which the message names).
    """
    if unit not in AT_UNITS:
        raise InputFileError(f'--at-unit must be one of {", ".join(AT_UNITS)}, got {unit!r}')
    if unit != 'auto':
        return _in_unit(path, unit)
    t_ns = read_stamps_file(path)
    if span_ns is None or len(span_ns) == 0:
        return t_ns
    start, end = int(span_ns[0]), int(span_ns[-1])
    margin = max(end - start, int(MIN_MARGIN_S * NS_PER_S))
    near = (t_ns >= start - margin) & (t_ns <= end + margin)
    if np.any(near):
        return t_ns
    tokens = [tok for _, tok in _first_tokens(path)]
    if len(tokens) != t_ns.shape[0]:
        return t_ns
    name = other_unit(tokens, lambda scaled: (scaled >= start) & (scaled <= end))
    if name is not None:
        raise InputFileError(
            f'{path}: its integer stamps read as nanoseconds ({tokens[0]} ns, ...) are '
            f'nowhere near the input ({start} .. {end} ns) but fit it as {name}: pass '
            f'--at-unit {name} (or --at-unit ns to keep nanoseconds)')
    return t_ns


def other_unit(tokens: list[str], fits) -> str | None:
    """
    The unit (``'s'``, ``'ms'``, ``'us'``) in which integer tokens fit, or None: the auto rule.

    Called once the stamps read as nanoseconds fit nothing. ``fits(scaled_ns)`` tells, per
    stamp (a float64 array of nanoseconds), whether it falls where the data is: inside an
    input's range (``interpolate --at``), or served by the node (``call --at``). A unit fits
    when at least ``FIT_SHARE`` of the integer tokens fit in it; the smallest unit is tried
    first.
    """
    values = np.array([float(tok) for tok in tokens if _is_integer(tok)], dtype=np.float64)
    if not values.size:
        return None
    for name in ('s', 'ms', 'us'):
        inside = np.asarray(fits(values * NS_PER_UNIT[name]), dtype=bool)
        if np.count_nonzero(inside) >= FIT_SHARE * values.size:
            return name
    return None


def stamps_from_tokens(tokens: list[str], unit: str = 'auto') -> list[int]:
    """
    Stamps (int ns) of command-line tokens in ``unit``; ``auto`` reads them as ``--at`` files do.

    Raises
    ------
    InputFileError
        A token that is not a number in the unit (or a stamp), or outside int64 ns, named.
    """
    from pose_interp.io.stamps import ns_from_stamp_token

    if unit not in AT_UNITS:
        raise InputFileError(f'--at-unit must be one of {", ".join(AT_UNITS)}, got {unit!r}')
    out = []
    for token in tokens:
        if unit == 'auto':
            try:
                out.append(ns_from_stamp_token(token))
            except ValueError as err:
                raise InputFileError(f'--at {token!r}: {err}') from err
            continue
        if _NUMBER_RE.fullmatch(token) is None:
            raise InputFileError(f'--at {token!r}: not a number of {unit}')
        ns = int((Decimal(token) * Decimal(NS_PER_UNIT[unit])).to_integral_value(
            rounding=ROUND_HALF_EVEN))
        if not INT64_MIN <= ns <= INT64_MAX:
            raise InputFileError(f'--at {token!r} {unit} is outside the int64 nanosecond range')
        out.append(ns)
    return out
