"""The engine: systems built, batched and run.

Process-wide settings (``runtime``), a function of one system over a batch
(``batching``), the System and its assembly (``system``), compiled
programs shared between runners (``programs``), the chunked, recovering
runner on the host (``runner``) and the in-graph window (``windows``),
packing and settling (``packing``), a run's options (``options``), the
sweeps (``sweep``) and the user-facing ``build_system`` / ``run``
(``api``). Imports the model, io and analysis layers only.
"""
