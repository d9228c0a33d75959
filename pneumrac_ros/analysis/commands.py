"""CLI sub-commands of the analysis layer (plot, export, report, bag repair)."""


def register(subparsers):
    """Add this module's sub-commands to the ``pneumrac`` parser."""
