"""Systems and design mathematics of multirate-arm.

Leaf systems (one per module) and the plain numpy design functions they use.
Section numbers (§) refer to ``DESIGN.md`` at the repository root.
"""
