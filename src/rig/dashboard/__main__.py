"""``python -m rig.dashboard CYCLE_RING CONTROL [REFRESH_HZ]``."""

from rig.dashboard.live import main

raise SystemExit(main())
