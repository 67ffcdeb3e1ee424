"""``python -m services.actor ...``: the sim actor, as ``dextairity actor ...``."""

import sys

from services.actor.service import COMMAND

sys.exit(COMMAND.main())
