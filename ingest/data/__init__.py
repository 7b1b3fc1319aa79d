"""Shipped DBC message sets and their mapping files (package data)."""
