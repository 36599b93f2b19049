<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="x1" from="x_in" to="x_split" numLanes="3" speed="13.89"/>
    <edge id="x2" from="x_split" to="x_out" numLanes="3" speed="13.89"/>
    <edge id="xoff" from="x_split" to="x_off" numLanes="1" speed="13.89" shape="600.0,-6.0 700.0,-25.0 850.0,-110.0"/>
</edges>
