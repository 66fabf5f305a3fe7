<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="lagvalve" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
  description="First-order valve exported by another tool (test fixture)" generationTool="hand" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="lagvalve" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true"/>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="cmd" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="spool" valueReference="1" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="T" valueReference="2" causality="parameter" variability="fixed" initial="exact"><Real start="6.366e-4" unit="s"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2"/></Outputs>
  </ModelStructure>
</fmiModelDescription>
