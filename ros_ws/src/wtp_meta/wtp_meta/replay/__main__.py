"""``python -m wtp_meta.replay``: the replay command."""

import sys

from wtp_meta.replay.check import main

sys.exit(main())
