"""Learning: the backward learning flow, durable sample buffers and background model updates."""
