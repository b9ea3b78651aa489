"""The one exception for what a user got wrong: a bad id, setting, file or perturbation.

``Refused`` carries a message that names the problem, and is raised before anything changes. The REST API answers it
with 400; any other exception is a bug (500, logged). It is a ``ValueError``, so callers that catch bad input as
``ValueError`` keep working.
"""

from __future__ import annotations


class Refused(ValueError):
    """Input refused with a message naming the problem; nothing was changed."""
