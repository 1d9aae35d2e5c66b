"""``katanad serve``: the long-running service next to the arm (systemd, Zenoh status and control).

- ``config``: the service config (``/etc/katanad/katanad.yaml``), validated like a plan;
- ``notify``: sd_notify over ``$NOTIFY_SOCKET`` (READY, STATUS, WATCHDOG, STOPPING);
- ``daemon``: the service itself: one bus and tracker connection, publishers, queryables, the
  campaign worker;
- ``client``: the other end, used by ``katanad run-campaign --daemon`` and ``katanad abort``.
"""
