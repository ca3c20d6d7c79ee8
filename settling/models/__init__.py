"""Learned models, one file per family: ``base`` (the plug-in interface, the MLP, the encoders), ``proposal``,
``critic``, ``mdn``, ``ddpm``, ``ibc``. A config names a model by its class (``_target_``)."""
