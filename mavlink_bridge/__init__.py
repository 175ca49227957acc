"""MAVLink 2 bridge exposing a TedHR controller as flight software over UDP."""
