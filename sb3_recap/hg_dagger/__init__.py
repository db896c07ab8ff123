"""HG-DAgger: imitation of the human's steps (demonstrations and corrections), RECAP's same-data peer."""

from sb3_recap.hg_dagger.hg_dagger import HGDAgger

__all__ = ["HGDAgger"]
