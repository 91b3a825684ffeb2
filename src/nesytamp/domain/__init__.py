"""The PDDL domain (paper Tables I-III) and its metadata, loaded and validated.

``load_domain()`` reads the packaged ``disassembly.pddl`` through unified-planning and joins
the neural predicates' definitions (``nesytamp.domain.predicates``) and ``disassembly.json``
(where the other predicates come from, the goal, verified effects).
"""

from nesytamp.domain.action import ActionSchema
from nesytamp.domain.errors import DomainError
from nesytamp.domain.model import Domain, PredicateInfo, load_domain

__all__ = ["ActionSchema", "Domain", "DomainError", "PredicateInfo", "load_domain"]
