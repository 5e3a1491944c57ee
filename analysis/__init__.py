"""Pure computation on data: the bristle-bot model, video reading, dot tracking, kinematics."""
