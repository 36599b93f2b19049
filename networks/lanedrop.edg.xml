<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="d1" from="d_in" to="d_drop" numLanes="2" speed="13.89"/>
    <edge id="d2" from="d_drop" to="d_out" numLanes="1" speed="13.89"/>
</edges>
