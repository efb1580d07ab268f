"""Readers, one per input format, behind one Protocol and a registry (see :mod:`.base`)."""

from dungeon.recordings.base import FORMATS, Reader, get_reader, guess_format, read

__all__ = ["FORMATS", "Reader", "get_reader", "guess_format", "read"]
