"""Per-process runtime: the parts of storage that hold a thread, a pool, a process or a lock.

Everything outside this package takes the caller's session and holds
nothing between calls.  Here each object lives as long as its process and
is built once, by the composition root (:mod:`api.services`):
:mod:`.hub` (the process's reader of the event log), :mod:`.leases` (which
process leads what), :mod:`.threads` and :mod:`.processes` (pools for
costly work), :mod:`.route_graph` and :mod:`.route_search` (the adjacency
held in memory), :mod:`.agents` (searching agents in worker processes),
:mod:`.housekeeping` (one pruner at a time), and :mod:`.loop` (the readers
and the writer that answer on the event loop itself).
"""
