"""The user's surfaces: the Python API facade (:mod:`.api`) and the command line (:mod:`.cli`, one
module per command group), which call the layers below.
"""
