"""MorphoGear companion: the program that runs on the robot's computer."""
