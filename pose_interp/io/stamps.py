"""
Exact stamps from text: decimal seconds or integer nanoseconds to ``int`` nanoseconds.

A float64 holds about 16 significant digits, and an epoch stamp in nanoseconds has 19, so
``int(float(text) * 1e9)`` is off by up to ~100 ns. These parsers work on the decimal digits.
"""

from __future__ import annotations

from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
import os
import re

import numpy as np

from pose_interp.io.errors import InputFileError

NS_PER_S = 1_000_000_000
INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1
# Plain ASCII decimal numbers; Python's int() and Decimal() would also take '1_0', 'nan', '٣'.
_DECIMAL_RE = re.compile(r'[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?')
_INTEGER_RE = re.compile(r'[+-]?\d+')
_SCALE = Decimal(NS_PER_S)


def ns_from_seconds_text(text: str) -> int:
    """
    Nanoseconds from a decimal number of seconds, rounded half to even past 9 decimals.

    Parameters
    ----------
    text : str
        For example ``'1311868163.8697'`` or ``'1.403715529112143517e+09'``.

    Returns
    -------
    int
        The stamp in nanoseconds, within the int64 range.

    Raises
    ------
    ValueError
        ``text`` is not a finite decimal number, or falls outside the int64 range.
    """
    if _DECIMAL_RE.fullmatch(text) is None:
        raise ValueError(f'not a decimal number of seconds: {text!r}')
    head, dot, frac = text.partition('.')
    if 'e' not in text and 'E' not in text and len(frac) <= 9:
        sign = -1 if head.startswith('-') else 1
        whole = head.lstrip('+-') or '0'
        ns = sign * (int(whole) * NS_PER_S + int((frac + '000000000')[:9]))
    else:
        try:
            ns = int((Decimal(text) * _SCALE).to_integral_value(rounding=ROUND_HALF_EVEN))
        except (InvalidOperation, OverflowError) as err:
            raise ValueError(f'not a decimal number of seconds: {text!r}') from err
    if not INT64_MIN <= ns <= INT64_MAX:
        raise ValueError(f'stamp {text!r} s is outside the int64 nanosecond range')
    return ns


def ns_from_stamp_token(text: str) -> int:
    """
    Nanoseconds from a token that is seconds if it has a decimal point or an exponent, else ns.

    Raises
    ------
    ValueError
        ``text`` is neither form, or falls outside the int64 range.
    """
    if _INTEGER_RE.fullmatch(text) is not None:
        ns = int(text)
        if not INT64_MIN <= ns <= INT64_MAX:
            raise ValueError(f'stamp {text!r} ns is outside the int64 range')
        return ns
    return ns_from_seconds_text(text)


def seconds_text_from_ns(t_ns: int) -> str:
    """Exact decimal seconds, 9 decimals, from integer ns (``-1`` -> ``'-0.000000001'``)."""
    t = int(t_ns)
    sign = '-' if t < 0 else ''
    whole, frac = divmod(abs(t), NS_PER_S)
    return f'{sign}{whole}.{frac:09d}'


def read_stamps_file(path: str | os.PathLike[str]) -> np.ndarray:
    """
    Stamps, one per line, from a text file, as int64 nanoseconds in file order.

    A token with a decimal point or an exponent is seconds, a bare integer nanoseconds. Blank
    lines and ``#`` comments are skipped; only the first token of a line is read, so a TUM file
    gives its stamps too.

    Raises
    ------
    InputFileError
        The file cannot be read, holds no stamp, or a line is not a stamp (named by number).
    """
    try:
        with open(path, encoding='utf-8') as handle:
            lines = handle.read().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f'{path}: cannot read stamps: {err}') from err
    out = []
    for number, line in enumerate(lines, start=1):
        token = line.split(None, 1)[0] if line.strip() else ''
        if not token or token.startswith('#'):
            continue
        try:
            out.append(ns_from_stamp_token(token.rstrip(',')))
        except ValueError as err:
            raise InputFileError(f'{path}:{number}: {err}') from err
    if not out:
        raise InputFileError(f'{path}: no stamps in the file')
    return np.array(out, dtype=np.int64)
