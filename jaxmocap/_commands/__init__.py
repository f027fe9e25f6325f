"""Sub-commands of ``jaxmocap``; one module each, discovered by :mod:`jaxmocap.cli`."""
