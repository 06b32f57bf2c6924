"""The bridge daemon: the sans-I/O core on a live MAVLink link.

``bridge.daemon.loop``
    The control thread: wait on the socket, receive, ``handle``, ``tick``, send.
``bridge.daemon.link``
    The bridge's own link: sockets read here, frames decoded by pymavlink.
``bridge.daemon.writer``
    tlog, state CSV and checkpoint written off the control path, by one thread.
``bridge.daemon.checkpoint``
    The controller's state saved atomically and read back on restart.
"""
