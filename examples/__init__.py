"""User controllers that live outside the package (docs/own-controller.md): run them with
``sfrj campaign run NAME --controller examples.mrac:MRAC``."""
