"""The dissertation's chapters reproduced, one module per chapter, each flown through the bridge
and measured from its logs; registered as studies (kind "study") in :mod:`harness.registry`."""
