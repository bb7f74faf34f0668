"""Sub-commands of ``labrig``: one module each, discovered by :func:`labrig.cli.build_parser`."""
