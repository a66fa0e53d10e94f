"""HTTP routers: request parsing and response shaping only; the rules are in ``app.services``."""
