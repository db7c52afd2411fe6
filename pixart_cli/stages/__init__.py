"""Pipeline stages: one module per stage, each with pure library entry points (docs/contracts.md)."""
