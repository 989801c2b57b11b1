"""
Compiled kernels of the core (C, built by ``setup.py``; see ``docs/speed.md``).

``_spline`` holds the state and the hot paths of the ``spline`` method: build (basis, band
solve, chord steps), the append window solve, and evaluation with derivatives. It uses only the
C API of Python (buffers, no numpy headers), so one build serves every numpy version.
``_gp`` holds the ``gp`` method's per-append filter step. ``_covariance`` the first-order
covariance through a window of samples, one stamp (``spline``'s scalar ``covariance_one``: the
not-a-knot weights of one window, the transported rotation Jacobians and the sum; its
plain-Python reference is ``core.covariance``'s ``*_one`` functions) or many (every window
method's array path, without the GIL; each method keeps its numpy as the reference), in the
same style.
"""
