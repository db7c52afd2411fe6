"""Readers and writers of pipeline files that are more than one JSON document: the capture JSON Lines file, the DBC."""
