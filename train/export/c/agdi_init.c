void ${P}_init(${P}_state *st)
{
    ${P}_reset(st);
}
