// Counts the float operations of one step of an export (QG_SOURCE), averaged over the cost flight.
#include "cost_count.hpp"
#include QG_SOURCE
#include <cstdio>
#undef float
#include "cost_inputs.h"
#define float QgCf

int main()
{
    static QG_ENTRANT_STATE st;
    QgCf m[12], r[12], o[4];
    const int steps = 1000;
    QG_ENTRANT_INIT(&st);
    for (int k = 0; k < steps; k++) {
        QG_COST_INPUTS(k, m, r);
        QG_ENTRANT_STEP(&st, m, r, o);
    }
    std::printf("{\"add\": %.2f, \"mul\": %.2f, \"div\": %.2f, \"sqrt\": %.2f, \"cmp\": %.2f, \"math\": %.2f}\n",
                QgCount::add / (double)steps, QgCount::mul / (double)steps, QgCount::div / (double)steps,
                QgCount::sqrt / (double)steps, QgCount::cmp / (double)steps, QgCount::fn / (double)steps);
    return 0;
}
