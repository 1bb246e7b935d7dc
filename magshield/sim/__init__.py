"""The simulator: humanoid, motion clips, magnetic scenes, sensor models, playback, synthesis."""
