"""parsph: parallel ISPH for self-compacting concrete with steel fibres."""
__version__ = "0.1.0"
