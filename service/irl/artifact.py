"""The controller artifact, from the client's controller runtime.

:mod:`persona_client.runtime.artifact` holds the one reader and writer of the
``persona-controller`` format (``.npz`` with a JSON header, no pickle) and the numpy policy of
every controller kind, so a controller runs where only the client is installed; the learning
library builds its controllers with the same class.
"""

from __future__ import annotations

from persona_client.runtime import artifact as _runtime
from persona_client.runtime.artifact import *  # noqa: F403 - the one implementation

__all__ = _runtime.__all__
