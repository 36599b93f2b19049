<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="t1" from="t_in" to="t_mid" numLanes="2" speed="13.89"/>
    <edge id="t2" from="t_mid" to="t_out" numLanes="2" speed="13.89"/>
</edges>
