<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane urban road (50 km/h) whose inner lane ends at 500 m: drivers in it must merge into the outer lane,
     cutting in ahead of whoever drives there (the driver-style world's cut-in layout). -->
<nodes>
    <node id="d_in" x="0.0" y="0.0" type="priority"/>
    <node id="d_drop" x="500.0" y="0.0" type="priority"/>
    <node id="d_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
