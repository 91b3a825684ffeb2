"""Planning: PDDL problems from symbolic states, solved through unified-planning."""
