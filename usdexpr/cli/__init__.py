"""Command-line interface: one module per subcommand, each thin.

A subcommand module defines ``NAME``, ``HELP`` (one line), ``ORDER`` (an int
that places it in ``usdexpr --help``), ``add_arguments(parser)`` and
``main(args) -> int``; its docstring is the ``--help`` description and
``EPILOG`` (optional) holds real example command lines.
"""
