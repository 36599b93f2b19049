<?xml version="1.0" encoding="UTF-8"?>
<!-- Three-lane urban road (50 km/h) with a one-lane exit from the outer lane at 600 m: a driver in the inner lane
     bound for the exit must change lanes twice through the traffic (the driver-style world's lane-change layout). -->
<nodes>
    <node id="x_in" x="0.0" y="0.0" type="priority"/>
    <node id="x_split" x="600.0" y="0.0" type="priority" shape="596,0.5 642,0.5 642,-14.5 596,-14.5"/>
    <node id="x_out" x="1000.0" y="0.0" type="priority"/>
    <node id="x_off" x="850.0" y="-122.05" type="priority"/>
</nodes>
