"""Identification of an autopilot's attitude/thrust response: a fixed input script, runners, analysis."""
