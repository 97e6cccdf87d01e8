"""A leg as a manipulator: moving one limb's foot (and its gripper) while the other three stand."""
