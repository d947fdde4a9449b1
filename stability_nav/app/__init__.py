"""The application wing of stability-nav: the ``stability-nav`` command line (:mod:`stability_nav.app.cli`),
the demo (:mod:`stability_nav.app.demo`) and the progress-bar trial runner (:mod:`stability_nav.app.progress`).

Nothing in the library imports this package; it composes library calls for people at a terminal.
"""
