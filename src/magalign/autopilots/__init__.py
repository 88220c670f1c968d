"""How autopilots correct their magnetometers, and magalign's calibrations in their parameters.

One module per firmware (``ardupilot``, ``px4``): its parameters, the order in which its source
applies them to a raw reading, their bounds, and its parameter files. ``rotations`` holds each
firmware's list of mounting rotations; ``devices`` decodes the device ids both firmwares log.
"""
