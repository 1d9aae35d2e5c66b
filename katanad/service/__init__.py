"""``katanad serve``: the long-running service next to the arm (systemd, Zenoh status and control).

- ``config``: the service config (``/etc/katanad/katanad.yaml``), validated like a plan;
- ``notify``: sd_notify over ``$NOTIFY_SOCKET`` (READY, STATUS, WATCHDOG, STOPPING);
- ``logs``: the log lines (syslog priorities under journald);
- ``daemon``: the service itself: one bus and tracker connection, its main loop and publishers;
- ``queries``: the Zenoh queryables (status, control/start, control/abort) and their replies;
- ``admission``: what a remote start may run (this robot, this bus, paths confined to the data
  directory) and what an abort names;
- ``worker``: the campaign thread and the summary of its end;
- ``status``: the parts of the status reply;
- ``client``: the other end, used by ``katanad run-campaign --daemon`` and ``katanad abort``.
"""
