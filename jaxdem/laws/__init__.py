"""Force laws, one per module, all with the shape documented in ``jaxdem.laws.base``."""
