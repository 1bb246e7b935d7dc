"""MagShield bench: physics simulation and evaluation for magnetically robust sparse inertial mocap.

Layout:
- ``magshield.method``: the MagShield method (ESKF, detectors, yaw corrector, pipeline) and peers.
  It never imports ``magshield.sim``: it runs unchanged on real recordings.
- ``magshield.sim``: humanoid, motion clips, magnetic scenes, sensor models, playback, synthesis.
- ``magshield.eval``: metrics against the truth, scenario suites, reports.
- ``magshield.interface``: the ``magshield`` command line and rerun logging.
- ``magshield.recording``: the Recording file, the one contract between simulator and method.
"""

__version__ = "0.1.0"
