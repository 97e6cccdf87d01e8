"""The front floor: the ``morphogear`` command line and the off-board side (the MAVSDK client
helpers and the mission runner). It may import every other package; nothing imports it."""
