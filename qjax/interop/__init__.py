"""Adapters that hand qjax's networks to other libraries' training loops."""
