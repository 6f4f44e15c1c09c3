"""The PATO rig's parameter files, installed as the package data ``tmd.pato_params``.

This folder is the one copy of them (setup.py maps it onto the package); ``tmd``
finds them with importlib.resources from any folder, and ``--params DIR`` overrides.
"""
