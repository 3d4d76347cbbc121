"""The mock's local frame is PX4's: ``flightstack.local_frame`` (one definition for everything that flies)."""

from flightstack.local_frame import LocalFrame

__all__ = ["LocalFrame"]
