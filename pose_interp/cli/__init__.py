"""
The ``pose-interp`` command-line tool: one parser module and one run function per command.

``main.py`` builds the parser from each command module's ``add_parser`` and dispatches to its
``run``; shared input loading, stamp sources, progress and messages live in ``common.py``.
"""
