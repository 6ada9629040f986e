"""Feedback (DESIGN §7): the LQR servo's design and system, the passivity-based controller."""
