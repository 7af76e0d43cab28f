<?xml version="1.0"?>
<!--
  Aerosonde electric motor: Beard and McLain, "Small Unmanned Aircraft", 2012, App. E,
  corrected parameter set (mavsim_public): KV 145 rpm/V, winding resistance 0.042 ohm,
  no-load current 1.5 A, battery 44.4 V (12S). Modelled with JSBSim's brushless_dc_motor.
-->
<brushless_dc_motor name="aerosonde_motor">
  <velocityconstant> 145 </velocityconstant>
  <coilresistance> 0.042 </coilresistance>
  <noloadcurrent> 1.5 </noloadcurrent>
  <maxvolts> 44.4 </maxvolts>
</brushless_dc_motor>
