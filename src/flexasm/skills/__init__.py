"""Object-centric robot skills: scripted and adaptive insertion."""
