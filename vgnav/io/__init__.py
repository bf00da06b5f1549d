"""Reading and writing flight directories (EuRoC/ASL layout, extended).

Modules:
    csvio: strict CSV parsing/writing shared by every sensor file.
    sensor_yaml: sensor.yaml / flight.yaml parsing, validation and writing.
    flight_reader: :func:`read_flight` and the per-file readers (incl. ``landmarks.csv``).
    flight_writer: :func:`write_flight` (atomic), :func:`write_landmarks_csv`.
    atomic: :func:`atomic_path`, replace a file through a temporary sibling.
    flight_summary: :func:`summarize` (what ``vgnav info`` prints).

The on-disk format is described in docs/flight-format.md.
"""
