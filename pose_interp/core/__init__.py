"""
The math core: pure functions and small classes on numpy arrays (standard library, numpy, scipy).

Nothing here imports ROS, message packages or bag libraries; ``test/test_core_purity.py`` checks.
"""
