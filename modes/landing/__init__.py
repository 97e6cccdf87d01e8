"""Landing on the legs: the pre-shape for touchdown, each leg's touchdown from its servos, a
touching leg yielding while the others reach on, and the body levelled before it stands."""
