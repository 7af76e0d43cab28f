<?xml version="1.0"?>
<!--
  Aerosonde-XL 30 in propeller: the Aerosonde's 20 in propeller scaled by 1.5 (same CT(J), CQ(J)),
  Beard and McLain 2012, App. E, corrected set (mavsim_public):
    CT(J) = 0.09357 - 0.06044 J - 0.1079 J^2
    CQ(J) = 0.00523 + 0.00497 J - 0.01664 J^2,   J = V / (n D)
  JSBSim wants the power coefficient: P = C_POWER rho n^3 D^5 with P = 2 pi n Q, so C_POWER = 2 pi CQ.
  Tables below are those polynomials evaluated every 0.1 in J (exact up to linear interpolation).
  ixx: the Aerosonde value x k^5 = 7.59.
-->
<propeller name="aerosonde_xl_prop">
  <ixx unit="KG*M2"> 0.0456 </ixx>
  <diameter unit="IN"> 30 </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
      0.00   0.09357
      0.10   0.08645
      0.20   0.07717
      0.30   0.06573
      0.40   0.05213
      0.50   0.03638
      0.60   0.01846
      0.70  -0.00161
      0.80  -0.02384
      0.90  -0.04823
      1.00  -0.07477
      1.10  -0.10347
      1.20  -0.13433
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
      0.00   0.03286
      0.10   0.03494
      0.20   0.03492
      0.30   0.03282
      0.40   0.02862
      0.50   0.02234
      0.60   0.01396
      0.70   0.00349
      0.80  -0.00907
      0.90  -0.02372
      1.00  -0.04046
      1.10  -0.05930
      1.20  -0.08022
    </tableData>
  </table>
</propeller>
