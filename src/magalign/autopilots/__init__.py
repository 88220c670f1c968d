"""How autopilots correct their magnetometers, and magalign's calibrations in their parameters.

One module per firmware (``ardupilot``, ``px4``): its parameters, the order in which its source
applies them to a raw reading, their bounds, and its parameter files. ``rotations`` holds each
firmware's list of mounting rotations; ``devices`` decodes the device ids both firmwares log;
``paramfiles`` writes and reads the files the ground stations load (ArduPilot ``.parm``,
QGroundControl ``.params``).

The two firmwares differ where it matters for a calibration: ArduPilot rotates first and then
*adds* its offsets (milligauss, vehicle frame), scales, applies a symmetric matrix and adds the
motor term; PX4 adds its power compensation and *subtracts* its offsets (Gauss, sensor frame),
applies a symmetric matrix, then rotates. ``docs/autopilots.md`` gives both with their sources.
"""
