"""The engine: systems built, batched and run.

Process-wide settings (``runtime``), a function of one system over a batch
(``batching``), the System and its assembly (``system``), the chunked,
recovering runner (``runner``), packing and settling (``packing``), the
sweeps (``sweep``) and the user-facing ``build_system`` / ``run`` (``api``).
Imports the model, io and analysis layers only.
"""
