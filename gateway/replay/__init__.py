"""Log replay: a recorded CAN log through the same :class:`~gateway.node.GatewayNode`.

:mod:`gateway.replay.run` streams a log (every format python-can reads) through the node
on its own cycle grid in log time; :mod:`gateway.replay.outputs` writes what it saw.
"""
