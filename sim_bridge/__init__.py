"""The ELMA robot: its LOM definition now, the embedded simulation as it comes."""
