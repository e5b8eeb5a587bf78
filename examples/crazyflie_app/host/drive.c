/* Host driver of the app (tests/test_export_crazyflie.py): each stdin line is one control period,
 *   px py pz vx vy vz qx qy qz qw gx gy gz spx spy spz svx svy svz sax say saz yaw_deg yawrate_deg
 * (the firmware's state estimate, gyro in deg/s, the setpoint in modeAbs); it calls the hook at
 * that period's first stabilizer tick and prints the four normalised motor forces. */
#include <stdio.h>

#include "controller.h"

#ifndef QG_PERIOD_TICKS
#error "define QG_PERIOD_TICKS (stabilizer ticks per control period)"
#endif

int main(void)
{
    float v[24];
    state_t state = {0};
    sensorData_t sensors = {0};
    setpoint_t setpoint = {0};
    control_t control = {0};
    stabilizerStep_t step = 0;
    controllerOutOfTreeInit();
    if (!controllerOutOfTreeTest()) {
        return 2;
    }
    setpoint.mode.x = setpoint.mode.y = setpoint.mode.z = modeAbs;
    for (;;) {
        int i, n = 0;
        for (i = 0; i < 24; i++) {
            n += scanf("%f", &v[i]);
        }
        if (n != 24) {
            break;
        }
        state.position.x = v[0], state.position.y = v[1], state.position.z = v[2];
        state.velocity.x = v[3], state.velocity.y = v[4], state.velocity.z = v[5];
        state.attitudeQuaternion.x = v[6], state.attitudeQuaternion.y = v[7];
        state.attitudeQuaternion.z = v[8], state.attitudeQuaternion.w = v[9];
        sensors.gyro.x = v[10], sensors.gyro.y = v[11], sensors.gyro.z = v[12];
        setpoint.position.x = v[13], setpoint.position.y = v[14], setpoint.position.z = v[15];
        setpoint.velocity.x = v[16], setpoint.velocity.y = v[17], setpoint.velocity.z = v[18];
        setpoint.acceleration.x = v[19], setpoint.acceleration.y = v[20], setpoint.acceleration.z = v[21];
        setpoint.attitude.yaw = v[22], setpoint.attitudeRate.yaw = v[23];
        controllerOutOfTree(&control, &setpoint, &sensors, &state, step);
        step += QG_PERIOD_TICKS;
        printf("%.9g %.9g %.9g %.9g %d\n", control.normalizedForces[0], control.normalizedForces[1],
               control.normalizedForces[2], control.normalizedForces[3], (int)control.controlMode);
    }
    return 0;
}
