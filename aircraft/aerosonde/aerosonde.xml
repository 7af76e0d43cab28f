<?xml version="1.0"?>
<!--
  Aerosonde small UAV for the dscvf-gcs SITL rig.
  Source of every number: R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory and Practice",
  Princeton University Press, 2012, Appendix E (Aerosonde), in the authors' later corrected parameter set
  (their mavsim_public course code). Coefficient tables and functions written for this project.

  Conventions (JSBSim): structural frame x aft, y right, z up (metres here); forces in lbf, moments in lbf*ft,
  built from aero/qbar-psf, metrics/Sw-sqft, metrics/bw-ft, metrics/cbarw-ft. Beard and McLain body signs:
  +aileron rolls right (Cl_da > 0), +elevator pitches nose down (Cm_de < 0), +rudder yaws nose left (Cn_dr < 0).
  Rate terms use the JSBSim normalisers aero/ci2vel = c/(2V) and aero/bi2vel = b/(2V).

  Lift (Beard and McLain eq. 4.9): linear CL0 + CLa*alpha blended into flat-plate lift past the stall with
  sigma(alpha), M = 50, alpha0 = 0.47 rad; tabulated in alpha (exact between breakpoints in the linear range).
  Drag: parabolic polar CD = CDp + (CL0 + CLa*alpha)^2 / (pi e AR) + CDde*|de|, CDp 0.043, e 0.9, AR = b^2/S;
  at cruise it agrees with the linear CD0 + CDa*alpha (0.0424 + 0.132 alpha) within 0.002.
  Mass 11 kg; Jx 0.8244, Jy 1.135, Jz 1.759, Jxz 0.1204 kg m^2.
-->
<fdm_config name="aerosonde" version="2.0" release="BETA">
  <fileheader>
    <author>dscvf-gcs project</author>
    <description>Aerosonde UAV after Beard and McLain 2012 App. E (corrected set)</description>
    <reference refID="Beard2012" author="R. W. Beard, T. W. McLain"
               title="Small Unmanned Aircraft: Theory and Practice, App. E" date="2012"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <htailarea unit="M2"> 0.0 </htailarea>
    <htailarm unit="M"> 0.0 </htailarm>
    <vtailarea unit="M2"> 0.0 </vtailarea>
    <vtailarm unit="M"> 0.0 </vtailarm>
    <location name="AERORP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="VRP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.8244 </ixx>
    <iyy unit="KG*M2"> 1.135 </iyy>
    <izz unit="KG*M2"> 1.759 </izz>
    <ixz unit="KG*M2"> 0.1204 </ixz>
    <emptywt unit="KG"> 11.0 </emptywt>
    <location name="CG" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <!-- structure contacts only: the rig spawns airborne and never lands -->
    <contact type="STRUCT" name="NOSE">
      <location unit="M"> <x> -0.8 </x> <y> 0.0 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 300 </damping_coeff>
    </contact>
    <contact type="STRUCT" name="LEFT_WING">
      <location unit="M"> <x> 0.1 </x> <y> -1.45 </y> <z> 0.0 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 300 </damping_coeff>
    </contact>
    <contact type="STRUCT" name="RIGHT_WING">
      <location unit="M"> <x> 0.1 </x> <y> 1.45 </y> <z> 0.0 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 300 </damping_coeff>
    </contact>
    <contact type="STRUCT" name="TAIL">
      <location unit="M"> <x> 1.2 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 300 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <engine file="aerosonde_motor">
      <thruster file="aerosonde_prop">
        <location unit="M"> <x> -0.40 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
        <p_factor> 0.0 </p_factor>
      </thruster>
    </engine>
  </propulsion>

  <flight_control name="aerosonde_fcs">
    <!-- surfaces: normalised command [-1, 1] to deflection: aileron and rudder +/-20 deg (0.3491 rad), elevator
         +/-30 deg (0.5236 rad): with Cma -2.74 and Cmde -0.99 full up elevator trims alpha 11 deg, CL 1.26,
         i.e. 1 g flight down to ~15.9 m/s (Aerosonde) -->
    <channel name="surfaces">
      <pure_gain name="fcs/aileron-pos-rad">
        <input> fcs/aileron-cmd-norm </input>
        <gain> 0.3491 </gain>
        <clipto> <min> -0.3491 </min> <max> 0.3491 </max> </clipto>
      </pure_gain>
      <pure_gain name="fcs/elevator-pos-rad">
        <input> fcs/elevator-cmd-norm </input>
        <gain> 0.5236 </gain>
        <clipto> <min> -0.5236 </min> <max> 0.5236 </max> </clipto>
      </pure_gain>
      <pure_gain name="fcs/rudder-pos-rad">
        <input> fcs/rudder-cmd-norm </input>
        <gain> 0.3491 </gain>
        <clipto> <min> -0.3491 </min> <max> 0.3491 </max> </clipto>
      </pure_gain>
    </channel>
  </flight_control>

  <aerodynamics>
    <axis name="LIFT">
      <function name="aero/force/Lift_alpha">
        <description>Lift due to alpha with post-stall blend (B and M eq. 4.9)</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <table>
            <independentVar lookup="row">aero/alpha-rad</independentVar>
            <tableData>
              -1.500  -0.1408
              -1.000  -0.7651
              -0.700  -0.6349
              -0.600  -0.5302
              -0.550  -0.5088
              -0.530  -0.5502
              -0.510  -0.6800
              -0.490  -0.9632
              -0.470  -1.3862
              -0.450  -1.7690
              -0.430  -1.9598
              -0.410  -1.9857
              -0.390  -1.9275
              -0.300  -1.4527
               0.000   0.2300
               0.300   1.9126
               0.390   2.3792
               0.410   2.4239
               0.430   2.3650
               0.450   2.1053
               0.470   1.6162
               0.490   1.0869
               0.510   0.7349
               0.530   0.5720
               0.550   0.5171
               0.600   0.5309
               0.700   0.6349
               1.000   0.7651
               1.500   0.1408
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/Lift_q">
        <description>Lift due to pitch rate, CLq = 7.95</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/ci2vel</property>
          <property>velocities/q-aero-rad_sec</property>
          <value> 7.95 </value>
        </product>
      </function>
      <function name="aero/force/Lift_elevator">
        <description>Lift due to elevator, CLde = 0.13</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/elevator-pos-rad</property>
          <value> 0.13 </value>
        </product>
      </function>
    </axis>

    <axis name="DRAG">
      <function name="aero/force/Drag_polar">
        <description>Parabolic polar: CDp + (CL0 + CLa alpha)^2 / (pi e AR); CDp 0.043, 1/(pi e AR) = 0.023209</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <sum>
            <value> 0.043 </value>
            <product>
              <value> 0.023209 </value>
              <pow>
                <sum> <value> 0.23 </value> <product> <value> 5.61 </value> <property>aero/alpha-rad</property> </product> </sum>
                <value> 2.0 </value>
              </pow>
            </product>
          </sum>
        </product>
      </function>
      <function name="aero/force/Drag_elevator">
        <description>Drag due to elevator deflection, CDde = 0.0135 per rad of |de|</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <abs> <property>fcs/elevator-pos-rad</property> </abs>
          <value> 0.0135 </value>
        </product>
      </function>
    </axis>

    <axis name="SIDE">
      <function name="aero/force/Side_beta">
        <description>Side force due to sideslip, CYb = -0.98</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>aero/beta-rad</property>
          <value> -0.98 </value>
        </product>
      </function>
      <function name="aero/force/Side_aileron">
        <description>Side force due to aileron, CYda = 0.075</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/aileron-pos-rad</property>
          <value> 0.075 </value>
        </product>
      </function>
      <function name="aero/force/Side_rudder">
        <description>Side force due to rudder, CYdr = 0.19</description>
        <product>
          <property>aero/qbar-psf</property>
          <property>metrics/Sw-sqft</property>
          <property>fcs/rudder-pos-rad</property>
          <value> 0.19 </value>
        </product>
      </function>
    </axis>

    <axis name="ROLL">
      <function name="aero/moment/Roll_beta">
        <description>Roll due to sideslip, Clb = -0.13</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value> -0.13 </value>
        </product>
      </function>
      <function name="aero/moment/Roll_p">
        <description>Roll damping, Clp = -0.51</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property> <property>velocities/p-aero-rad_sec</property>
          <value> -0.51 </value>
        </product>
      </function>
      <function name="aero/moment/Roll_r">
        <description>Roll due to yaw rate, Clr = 0.25</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property> <property>velocities/r-aero-rad_sec</property>
          <value> 0.25 </value>
        </product>
      </function>
      <function name="aero/moment/Roll_aileron">
        <description>Roll due to aileron, Clda = 0.17</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>fcs/aileron-pos-rad</property>
          <value> 0.17 </value>
        </product>
      </function>
      <function name="aero/moment/Roll_rudder">
        <description>Roll due to rudder, Cldr = 0.0024</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value> 0.0024 </value>
        </product>
      </function>
    </axis>

    <axis name="PITCH">
      <function name="aero/moment/Pitch_zero">
        <description>Pitch moment at zero alpha, Cm0 = 0.0135</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/cbarw-ft</property>
          <value> 0.0135 </value>
        </product>
      </function>
      <function name="aero/moment/Pitch_alpha">
        <description>Pitch stiffness, Cma = -2.74</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/cbarw-ft</property>
          <property>aero/alpha-rad</property>
          <value> -2.74 </value>
        </product>
      </function>
      <function name="aero/moment/Pitch_q">
        <description>Pitch damping, Cmq = -38.21</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/cbarw-ft</property>
          <property>aero/ci2vel</property> <property>velocities/q-aero-rad_sec</property>
          <value> -38.21 </value>
        </product>
      </function>
      <function name="aero/moment/Pitch_elevator">
        <description>Pitch due to elevator, Cmde = -0.99</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/cbarw-ft</property>
          <property>fcs/elevator-pos-rad</property>
          <value> -0.99 </value>
        </product>
      </function>
    </axis>

    <axis name="YAW">
      <function name="aero/moment/Yaw_beta">
        <description>Weathercock stability, Cnb = 0.073</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/beta-rad</property>
          <value> 0.073 </value>
        </product>
      </function>
      <function name="aero/moment/Yaw_p">
        <description>Yaw due to roll rate, Cnp = 0.069</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property> <property>velocities/p-aero-rad_sec</property>
          <value> 0.069 </value>
        </product>
      </function>
      <function name="aero/moment/Yaw_r">
        <description>Yaw damping, Cnr = -0.095</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>aero/bi2vel</property> <property>velocities/r-aero-rad_sec</property>
          <value> -0.095 </value>
        </product>
      </function>
      <function name="aero/moment/Yaw_aileron">
        <description>Adverse yaw, Cnda = -0.011</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>fcs/aileron-pos-rad</property>
          <value> -0.011 </value>
        </product>
      </function>
      <function name="aero/moment/Yaw_rudder">
        <description>Yaw due to rudder, Cndr = -0.069</description>
        <product>
          <property>aero/qbar-psf</property> <property>metrics/Sw-sqft</property> <property>metrics/bw-ft</property>
          <property>fcs/rudder-pos-rad</property>
          <value> -0.069 </value>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
