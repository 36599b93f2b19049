<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="b1" from="b_in" to="b_neck" numLanes="3" speed="13.89"/>
    <edge id="b2" from="b_neck" to="b_out" numLanes="1" speed="13.89"/>
</edges>
