"""Helpers shared by the tests: the environment contract suite and a scripted cloth."""
