"""The documentation's folder; a package only so that its table builders run as ``python -m docs.tables``."""
