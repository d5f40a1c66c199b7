"""The trackers as pure cores, no bus: people and their skeletons from depth frames
(:mod:`perception.skeleton`), the arm from its markers and encoders
(:mod:`perception.arm_tracker`), and the take/place gestures."""
