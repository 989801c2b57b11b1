"""
Compiled kernels of the core (C, built by ``setup.py``; see ``docs/speed.md``).

``_spline`` holds the state and the hot paths of the ``spline`` method: build (basis, band
solve, chord steps), the append window solve, and evaluation with derivatives. It uses only the
C API of Python (buffers, no numpy headers), so one build serves every numpy version.
"""
