"""Experiment files: one YAML per experiment -> a validated, frozen
:class:`~bpe_quadrotor_ros.config.schema.FormationConfig`. :mod:`.schema` holds the records and the ranges of their
values; :mod:`.yaml_loader` reads a file under hard bounds (:func:`~.yaml_loader.load_config`); :mod:`.parse`
validates the parsed mapping (:func:`~.parse.parse_config`: agents, sections, trajectory, spawn points, geofence);
:mod:`.checks` checks gains, vehicles and the sensing graph; :mod:`.fields` reads one typed field and quotes values
in bounded messages; :mod:`.trajectory_specs` builds the ``trajectory`` block and holds the spec helpers
(``check_keys``, ``spec_number``, ...); :mod:`.paths` finds the shipped ``config/`` folder and resolves a shipped name.
Import each name from the module that defines it.
"""
