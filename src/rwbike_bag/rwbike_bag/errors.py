"""The error of every bag function: :class:`BagError` (docs/bags.md)."""


class BagError(ValueError):
    """A bag that cannot be read or written as asked; the message names the file."""
