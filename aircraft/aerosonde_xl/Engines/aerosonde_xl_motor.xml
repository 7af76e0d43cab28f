<?xml version="1.0"?>
<!--
  Aerosonde-XL motor: the Aerosonde motor (Beard and McLain 2012 App. E, corrected set: KV 145 rpm/V,
  0.042 ohm, 1.5 A, 44.4 V) Froude-scaled by k = 1.5: KV / sqrt(k) = 118.4 rpm/V, R / k^3.5 = 0.01016 ohm,
  i0 x k^3.5 = 6.2 A, same 44.4 V. Shaft power scales by k^3.5 = 4.13.
-->
<brushless_dc_motor name="aerosonde_xl_motor">
  <velocityconstant> 118.4 </velocityconstant>
  <coilresistance> 0.01016 </coilresistance>
  <noloadcurrent> 6.2 </noloadcurrent>
  <maxvolts> 44.4 </maxvolts>
</brushless_dc_motor>
