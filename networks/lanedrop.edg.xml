<?xml version="1.0" encoding="UTF-8"?>
<!-- The lane that goes on after the drop (d2) continues the outer lane's line (its shape 1.6 m left of that lane's
     centre, as netconvert spreads lanes to the right of an edge's shape): no sideways jog at the drop. -->
<edges>
    <edge id="d1" from="d_in" to="d_drop" numLanes="2" speed="13.89"/>
    <edge id="d2" from="d_drop" to="d_out" numLanes="1" speed="13.89" shape="500.0,-3.2 1000.0,-3.2"/>
</edges>
