"""A SITL-style mock PX4 flight controller: the wire behaviour of PX4 plus a simulated world.

`MockFlightController` (server.py) speaks MAVLink 2 over UDP on 127.0.0.1; the world it
reports — true pose (flight.py), rotor shaft angles (rotors.py) — runs on one `WorldClock`
(clock.py), the clock the simulated microphones read too.
"""
