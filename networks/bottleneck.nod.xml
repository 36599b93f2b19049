<?xml version="1.0" encoding="UTF-8"?>
<!-- Three-lane urban road (50 km/h) narrowing to one lane at 700 m: under heavy demand the merge at the narrowing
     sends stop-and-go waves upstream (the driver-style world's stop-and-go layout). -->
<nodes>
    <node id="b_in" x="0.0" y="0.0" type="priority"/>
    <node id="b_neck" x="700.0" y="0.0" type="priority"/>
    <node id="b_out" x="1200.0" y="0.0" type="priority"/>
</nodes>
