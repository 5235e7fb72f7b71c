"""dronesem: ground station for LLM-driven indoor drone navigation."""
__version__ = "0.1.0"
