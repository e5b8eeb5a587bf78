/*
 * quad_gym_controller.c - a quad_gym export flown from the Crazyflie firmware's out-of-tree
 * controller hook (CONFIG_CONTROLLER_OOT). The exported entrant (`quad-gym export ... --format c
 * --out src/entrant`) is compiled into this file: QG_ENTRANT_SOURCE names its .c (Makefile).
 *
 * Every stabilizer tick (1000 Hz) the firmware calls controllerOutOfTree(); at the export's own
 * rate (QG_ENTRANT_DT, one of the firmware's RATE_* frequencies) this maps the firmware's state
 * estimate and setpoint to the export's contract (its header), steps it, and commands the four
 * motors as normalised forces; in between, the last command is held.
 *
 * Mapping (firmware -> contract; both world frames are x, y horizontal, z up):
 *   position, velocity  state->position, state->velocity (m, m/s)          -> measured[0..5]
 *   attitude            state->attitudeQuaternion: the firmware stores (x, y, z, w) in (q0..q3);
 *                       the contract's quaternion is (w, x, y, z)         -> Euler (phi, theta, psi)
 *                       by QG_ENTRANT_EULER_FROM_QUAT (state->attitude is in degrees, with the
 *                       legacy inverted pitch: not used)
 *   body rates          sensors->gyro, deg/s, body x forward, y left, z up -> rad/s, measured[9..11]
 *   reference           setpoint->position / velocity / acceleration (m, m/s, m/s^2) where its
 *                       mode is modeAbs (otherwise: hold the measured position, the setpoint's
 *                       velocity in modeVelocity, else 0); yaw setpoint->attitude.yaw (deg, -> rad,
 *                       wrapped) and setpoint->attitudeRate.yaw (deg/s -> rad/s); yaw acceleration 0
 *   motors              omega (rad/s) -> controlModeForce: normalizedForces[i] = (omega_i / omega_max)^2,
 *                       the thrust of rotor i over its maximum (thrust b omega^2). Rotor order is the
 *                       firmware's: 1 front-right, 2 back-right, 3 back-left, 4 front-left.
 * With no setpoint (setpoint->mode.z == modeDisable: not flying) the motors are off and the entrant
 * is reset, so that every flight starts from a reset state.
 */
#include <stdbool.h>
#include <stdint.h>

#include "app.h"

#include "FreeRTOS.h"
#include "task.h"

#define DEBUG_MODULE "QUADGYM"
#include "debug.h"

#include "controller.h"

#include QG_ENTRANT_SOURCE

#define QG_DEG2RAD 0.017453292519943295f

static QG_ENTRANT_STATE qgState;
static float qgForces[4];
static bool qgFlying;

void appMain(void)
{
    DEBUG_PRINT("quad_gym entrant %s waiting for the controller hook\n", QG_ENTRANT_HASH);
    while (1) {
        vTaskDelay(M2T(2000));
    }
}

void controllerOutOfTreeInit(void)
{
    int i;
    QG_ENTRANT_INIT(&qgState);
    for (i = 0; i < 4; i++) {
        qgForces[i] = 0.0f;
    }
    qgFlying = false;
}

bool controllerOutOfTreeTest(void)
{
    /* the export's period must be a whole number of stabilizer ticks */
    const float ticks = QG_ENTRANT_DT * RATE_MAIN_LOOP;
    return ticks >= 0.999f && fabsf(ticks - floorf(ticks + 0.5f)) < 1e-3f;
}

static float qgWrapPi(float a)
{
    const float two_pi = 6.28318530717958647692f;
    return a - two_pi * floorf((a + 0.5f * two_pi) / two_pi);
}

/* The firmware's estimate and setpoint as the contract's measured[12] and reference[12]. */
void qgContractInputs(const setpoint_t *setpoint, const sensorData_t *sensors, const state_t *state,
                      float measured[12], float reference[12])
{
    const float q[4] = {state->attitudeQuaternion.w, state->attitudeQuaternion.x, state->attitudeQuaternion.y,
                        state->attitudeQuaternion.z};
    measured[0] = state->position.x;
    measured[1] = state->position.y;
    measured[2] = state->position.z;
    measured[3] = state->velocity.x;
    measured[4] = state->velocity.y;
    measured[5] = state->velocity.z;
    QG_ENTRANT_EULER_FROM_QUAT(q, &measured[6]);
    measured[9] = sensors->gyro.x * QG_DEG2RAD;
    measured[10] = sensors->gyro.y * QG_DEG2RAD;
    measured[11] = sensors->gyro.z * QG_DEG2RAD;

    reference[0] = setpoint->mode.x == modeAbs ? setpoint->position.x : measured[0];
    reference[1] = setpoint->mode.y == modeAbs ? setpoint->position.y : measured[1];
    reference[2] = setpoint->mode.z == modeAbs ? setpoint->position.z : measured[2];
    reference[3] = setpoint->mode.x == modeDisable ? 0.0f : setpoint->velocity.x;
    reference[4] = setpoint->mode.y == modeDisable ? 0.0f : setpoint->velocity.y;
    reference[5] = setpoint->mode.z == modeDisable ? 0.0f : setpoint->velocity.z;
    reference[6] = setpoint->mode.x == modeAbs ? setpoint->acceleration.x : 0.0f;
    reference[7] = setpoint->mode.y == modeAbs ? setpoint->acceleration.y : 0.0f;
    reference[8] = setpoint->mode.z == modeAbs ? setpoint->acceleration.z : 0.0f;
    reference[9] = qgWrapPi(setpoint->attitude.yaw * QG_DEG2RAD);
    reference[10] = setpoint->attitudeRate.yaw * QG_DEG2RAD;
    reference[11] = 0.0f;
}

void controllerOutOfTree(control_t *control, const setpoint_t *setpoint, const sensorData_t *sensors,
                         const state_t *state, const stabilizerStep_t stabilizerStep)
{
    const uint32_t period = (uint32_t)(QG_ENTRANT_DT * RATE_MAIN_LOOP + 0.5f);
    int i;
    control->controlMode = controlModeForce;
    if (setpoint->mode.z == modeDisable) { /* not flying: motors off, the next flight starts reset */
        if (qgFlying) {
            QG_ENTRANT_RESET(&qgState);
            qgFlying = false;
        }
        for (i = 0; i < 4; i++) {
            qgForces[i] = 0.0f;
        }
    } else if (stabilizerStep % period == 0) {
        float measured[12], reference[12], omega[4];
        qgContractInputs(setpoint, sensors, state, measured, reference);
        QG_ENTRANT_STEP(&qgState, measured, reference, omega);
        qgFlying = true;
        for (i = 0; i < 4; i++) {
            const float w = omega[i] / QG_ENTRANT_OMEGA_MAX;
            qgForces[i] = w * w;
        }
    }
    for (i = 0; i < 4; i++) {
        control->normalizedForces[i] = qgForces[i];
    }
}
