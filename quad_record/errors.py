"""quad_record.errors: the root of every error quad_record's bag writing raises (one
exception root, after the ``mcap`` package), in its own module so that the writer
(quad_record.bag) and the message definitions it embeds (quad_record.msgdefs) both
derive from it without importing each other."""
from __future__ import annotations

__all__ = ['BagError']


class BagError(Exception):
    """Root of every error raised by quad_record's bag writing."""
