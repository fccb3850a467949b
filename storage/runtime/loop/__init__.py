"""Reads and one write answered on the event loop, for work too small to hand to a thread.

On SQLite each holds its own connections (:mod:`.sqlite_loop`); on
PostgreSQL an async pool.  Their statements are built from the ORM's tables
and compiled once per dialect, and each answers as its session-side twin
does: :mod:`.documents` (a node's document), :mod:`.robots` (what posing a
robot reads), :mod:`.file_reads` (a file's entry, bytes and slices) and
:mod:`.acks` (a send session's window acknowledgement).
"""
