"""The backward flow's rule sets, side by side: ``paper`` (He et al., exactly), ``geometric``
(the vision predicates' truth from the verified pose), ``probabilistic`` (blame by learnt
failure rates) and ``improved`` (the three combined, with explained pose correction,
abstention and force-consensus labels from failed tasks: ``provisional``). Each registers its
factory with ``nesytamp.learning.backward.register_rule_set``; the evidence they share is in
``nesytamp.learning.evidence``."""
