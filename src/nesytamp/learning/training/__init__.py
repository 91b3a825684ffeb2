"""The training machinery of continual learning: the background updater and its validation
gate (``updater``), replay of earlier samples (``replay``), the nominal anchor against
forgetting (``anchor``), and the transition priors learnt from traces and fused into
perception (``priors``)."""
