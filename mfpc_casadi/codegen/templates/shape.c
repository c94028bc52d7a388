
/* loop ${k}: the optimal error shape s(min(t, H)) of the plan, branch "${kind}" of decay_shape */
static ${real} shape${k}(${real} t)
{
    t = ${horizon};
    return ${expr};
}
