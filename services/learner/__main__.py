"""``python -m services.learner ...``: the learner service, as ``dextairity learner ...``."""

import sys

from services.learner.service import COMMAND

sys.exit(COMMAND.main())
