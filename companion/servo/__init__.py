"""The servo bus: a Dynamixel driver on dynamixel-sdk (P1 and P2), its control tables and faults."""
