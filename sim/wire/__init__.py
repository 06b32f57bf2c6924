"""The wire layer the plant and the bridge share: pymavlink set-up, message codecs,
signing, geodesy, tlog files and the mission protocol's items and files.

Nothing here imports :mod:`bridge`; see docs/architecture.md for the layering.
"""
