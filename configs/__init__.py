"""Configurations users copy and edit (shipped with the package for `strainwatch demo`)."""
