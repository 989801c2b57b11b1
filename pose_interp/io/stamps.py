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

from pose_interp.core.samples import NS_PER_S
from pose_interp.io.errors import InputFileError, StampError

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1
# Plain ASCII decimal numbers; Python's int() and Decimal() would also take '1_0', 'nan', '٣'.
_DECIMAL_RE = re.compile(r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?')
_INTEGER_RE = re.compile(r'[+-]?[0-9]+')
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
    StampError
        ``text`` is not a finite decimal number, or falls outside the int64 range.
    """
    if _DECIMAL_RE.fullmatch(text) is None:
        raise StampError(f'not a decimal number of seconds: {text!r}')
    head, dot, frac = text.partition('.')
    if 'e' not in text and 'E' not in text and len(frac) <= 9:
        sign = -1 if head.startswith('-') else 1
        whole = head.lstrip('+-') or '0'
        ns = sign * (int(whole) * NS_PER_S + int((frac + '000000000')[:9]))
    else:
        try:
            ns = int((Decimal(text) * _SCALE).to_integral_value(rounding=ROUND_HALF_EVEN))
        except (InvalidOperation, OverflowError) as err:
            raise StampError(f'not a decimal number of seconds: {text!r}') from err
    if not INT64_MIN <= ns <= INT64_MAX:
        raise StampError(f'stamp {text!r} s is outside the int64 nanosecond range')
    return ns


def ns_from_stamp_token(text: str) -> int:
    """
    Nanoseconds from a token that is seconds if it has a decimal point or an exponent, else ns.

    Raises
    ------
    StampError
        ``text`` is neither form, or falls outside the int64 range.
    """
    if _INTEGER_RE.fullmatch(text) is not None:
        ns = int(text)
        if not INT64_MIN <= ns <= INT64_MAX:
            raise StampError(f'stamp {text!r} ns is outside the int64 range')
        return ns
    return ns_from_seconds_text(text)


def seconds_text_from_ns(t_ns: int) -> str:
    """Exact decimal seconds, 9 decimals, from integer ns (``-1`` -> ``'-0.000000001'``)."""
    t = int(t_ns)
    sign = '-' if t < 0 else ''
    whole, frac = divmod(abs(t), NS_PER_S)
    return f'{sign}{whole}.{frac:09d}'


# Seconds with at most this many integer digits fit int64 nanoseconds (9_223_372_036 s).
_FAST_MAX_SECOND_DIGITS = 10
_FAST_MAX_SECONDS = 9_223_372_035
# Bare integers with fewer digits than int64's maximum always fit; with as many, compare.
_INT64_MAX_DIGITS = str(INT64_MAX).encode()


def fast_ns_from_tokens(tokens: list[str], *, integer_is_ns: bool,
                        ) -> tuple[np.ndarray, np.ndarray]:
    """
    Vectorised exact parse of the common token shapes; the rest is left to the scalar parsers.

    Handles ``[-]digits[.digits]`` with at most 9 decimals (and, when ``integer_is_ns``, bare
    integers as nanoseconds) with numpy string operations, digit by digit, no floats.

    Parameters
    ----------
    tokens : list of str or bytes
    integer_is_ns : bool
        A token without a decimal point is nanoseconds (``--at`` files) instead of seconds.

    Returns
    -------
    ns : numpy.ndarray, int64, shape (N,)
        Parsed stamps (0 where not parsed).
    slow : numpy.ndarray of int
        Indices of the tokens not parsed here: exponents, more than 9 decimals, non-ASCII, or
        not numbers at all. Give them to :func:`ns_from_seconds_text` /
        :func:`ns_from_stamp_token`, which parse or refuse them.
    """
    n = len(tokens)
    ns = np.zeros(n, dtype=np.int64)
    if n == 0:
        return ns, np.zeros(0, dtype=np.intp)
    if not hasattr(np, 'strings'):
        # numpy < 2 (Ubuntu 24.04 ships 1.26) has no np.strings ufuncs: all go the scalar way.
        return ns, np.arange(n)
    raw = np.array(tokens)
    if raw.dtype.kind == 'U':
        try:
            raw = raw.astype(np.bytes_)
        except UnicodeEncodeError:
            return ns, np.arange(n)
    elif raw.dtype.kind != 'S':
        return ns, np.arange(n)
    neg = np.strings.startswith(raw, b'-')
    # lstrip removes every leading '-': '--1' must not pass as '-1' (np.strings.slice would be
    # exact but needs numpy 2.3).
    body = np.where(neg, np.strings.lstrip(raw, b'-'), raw)
    head, dot, frac = np.strings.partition(body, b'.')
    head_len = np.strings.str_len(head)
    frac_len = np.strings.str_len(frac)
    has_dot = np.strings.str_len(dot) > 0
    head_ok = np.strings.isdigit(head) | ((head_len == 0) & has_dot & (frac_len > 0))
    frac_ok = np.strings.isdigit(frac) | (frac_len == 0)
    ok = head_ok & frac_ok & (frac_len <= 9) & ~np.strings.startswith(raw, b'--')
    if integer_is_ns:
        fits = (head_len < len(_INT64_MAX_DIGITS)) | (
            (head_len == len(_INT64_MAX_DIGITS)) & (head <= _INT64_MAX_DIGITS))
        as_ns = ok & ~has_dot & (head_len > 0) & fits
        as_s = ok & has_dot & (head_len <= _FAST_MAX_SECOND_DIGITS)
    else:
        as_ns = np.zeros(n, dtype=bool)
        as_s = ok & (head_len <= _FAST_MAX_SECOND_DIGITS)
    if np.any(as_ns):
        ns[as_ns] = head[as_ns].astype(np.int64)
    if np.any(as_s):
        whole = np.where(head_len[as_s] > 0, head[as_s], b'0').astype(np.int64)
        small = whole <= _FAST_MAX_SECONDS
        idx = np.flatnonzero(as_s)
        as_s[idx[~small]] = False
        parts = np.strings.ljust(frac[idx[small]], 9, b'0')
        ns[idx[small]] = whole[small] * NS_PER_S + parts.astype(np.int64)
    done = as_ns | as_s
    ns[done & neg] *= -1
    return ns, np.flatnonzero(~done)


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
        with open(path, 'rb') as handle:
            raw = handle.read()
        if not (b'#' in raw or b' ' in raw or b'\t' in raw or b',' in raw):
            # One token a line: the vectorised parse; any doubt goes to the line-by-line one.
            tokens = raw.split()
            ns, slow = fast_ns_from_tokens(tokens, integer_is_ns=True)
            if tokens and slow.size == 0:
                return ns
        text = raw.decode('utf-8')
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f'{path}: cannot read stamps: {err}') from err
    return _read_stamps_lines(path, text.splitlines())


def _read_stamps_lines(path, lines: list[str]) -> np.ndarray:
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
