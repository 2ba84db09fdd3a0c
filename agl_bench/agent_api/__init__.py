"""What a plug-in author needs: the task spec, the sealed batch view, the agent protocols and
adapters (:mod:`.base`), and the registry that finds agents by name (:mod:`.registry`).
"""
