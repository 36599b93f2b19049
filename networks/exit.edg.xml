<?xml version="1.0" encoding="UTF-8"?>
<!-- The ramp (xoff) leaves the outer lane tangentially: its lane's centre runs on from the outer lane's centre on a
     150-m arc to a heading of -0.5 rad (sampled every 2 m), then straight; no kink a tracker or a driver would feel. -->
<edges>
    <edge id="x1" from="x_in" to="x_split" numLanes="3" speed="13.89"/>
    <edge id="x2" from="x_split" to="x_out" numLanes="3" speed="13.89"/>
    <edge id="xoff" from="x_split" to="x_off" numLanes="1" speed="13.89" shape="600.00,-6.40 602.00,-6.41 604.00,-6.45 606.00,-6.52 608.00,-6.61 609.99,-6.73 611.99,-6.88 613.98,-7.05 615.97,-7.25 617.96,-7.48 619.94,-7.73 621.92,-8.01 623.90,-8.32 625.87,-8.65 627.84,-9.01 629.80,-9.39 631.76,-9.80 633.71,-10.24 635.66,-10.70 637.59,-11.19 639.53,-11.70 641.45,-12.24 643.37,-12.81 645.28,-13.40 647.18,-14.01 649.08,-14.66 650.96,-15.32 652.84,-16.02 654.71,-16.73 656.57,-17.47 658.41,-18.24 660.25,-19.03 662.08,-19.85 663.89,-20.69 665.69,-21.55 667.49,-22.44 669.27,-23.35 671.03,-24.29 671.91,-24.76 850.00,-122.05"/>
</edges>
