"""Log replay: a recorded CAN log through the same :class:`~gateway.node.GatewayNode`.

:mod:`gateway.replay.run` streams a log (every format python-can reads) through the node
on its own cycle grid in log time; :mod:`gateway.replay.outputs` writes what it saw;
:mod:`gateway.replay.compare` diffs the recomputed gateway frames against the recorded
ones; :mod:`gateway.replay.onto` plays a log onto a live bus; :mod:`gateway.replay.fleet`
replays many logs in parallel, locally or on a Dask cluster;
:mod:`gateway.replay.progress` draws the progress bar.
"""
