"""Core: what every part shares and nothing else - errors, validation, the configuration
dataclasses, result types and outcome enums, the controller/plant protocols, atomic file writes.

May import: numpy and the standard library only (no other qpmpc subpackage at run time).
"""
