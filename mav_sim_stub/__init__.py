"""Everything that stands in for the MorphoGear hardware: FC stub, servo bus emulator, MuJoCo world."""
