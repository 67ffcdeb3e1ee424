"""``python -m services.launch ...``: a learner and N actors, as ``dextairity launch ...``."""

import sys

from services.launch.launch import COMMAND

sys.exit(COMMAND.main())
